"""Shared helpers: the CLI binaries of the same build (MPCNAV_BIN_DIR, set by run-tests.sh)."""

import os
import pathlib
import struct
import subprocess

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
BIN_DIR = pathlib.Path(os.environ.get("MPCNAV_BIN_DIR", REPO / "target" / "release"))


def binary(name: str) -> pathlib.Path:
    """A binary (or example) of the build under test; skips nothing: a missing one fails."""
    for candidate in (BIN_DIR / name, BIN_DIR / "examples" / name):
        if candidate.exists():
            return candidate
    raise FileNotFoundError(
        f"{name} not found in {BIN_DIR}: build with `cargo build --workspace --bins` and "
        "`cargo test --workspace` (examples), as make test does"
    )


def run_cli(name: str, *args: str, stdin: str = "", check: bool = True) -> subprocess.CompletedProcess:
    out = subprocess.run(
        [str(binary(name)), *args],
        input=stdin,
        capture_output=True,
        text=True,
        timeout=600,
    )
    if check and out.returncode != 0:
        raise AssertionError(f"{name} {' '.join(args)} failed ({out.returncode}): {out.stderr}")
    return out


def cli_error_line(out: subprocess.CompletedProcess) -> str:
    """The one-line error a CLI printed, without its `error: ` prefix."""
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert lines, f"no error printed (exit {out.returncode})"
    last = lines[-1]
    return last.split("error: ", 1)[1] if "error: " in last else last


OBS, HIDDEN, ACT = 24, 256, 2
LAYERS = [(OBS, HIDDEN), (HIDDEN, HIDDEN), (HIDDEN, ACT), (HIDDEN, ACT)]  # fc1, fc2, mean, log_std


def random_weights(seed):
    """Layer weights [out, in] and biases [out], PyTorch's default initialisation, with the
    mean head's bias pushing forward so that the robot drives."""
    rng = np.random.default_rng(seed)
    layers = []
    for fan_in, fan_out in LAYERS:
        bound = 1 / np.sqrt(fan_in)
        w = rng.uniform(-bound, bound, (fan_out, fan_in)).astype(np.float32)
        b = rng.uniform(-bound, bound, fan_out).astype(np.float32)
        layers.append((w, b))
    layers[2][1][0] += 1.0
    return layers


def write_random_policy(path, seed, version=3, updates=1234):
    """A policy.bin in the learner's format (shm-types/src/policy_file.rs): magic, layout id 1,
    parameter count, version, updates, then every layer's weight and bias as float32 LE."""
    flat = np.concatenate([np.concatenate([w.ravel(), b]) for w, b in random_weights(seed)])
    with open(path, "wb") as f:
        f.write(b"MPCNAVP1" + struct.pack("<IIQQ", 1, flat.size, version, updates))
        f.write(flat.astype("<f4").tobytes())
    return path


@pytest.fixture
def tmp(tmp_path):
    return tmp_path
