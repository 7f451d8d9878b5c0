"""Shared helpers: the CLI binaries of the same build (MPCNAV_BIN_DIR, set by run-tests.sh)."""

import os
import pathlib
import subprocess

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
BIN_DIR = pathlib.Path(os.environ.get("MPCNAV_BIN_DIR", REPO / "target" / "debug"))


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


@pytest.fixture
def tmp(tmp_path):
    return tmp_path
