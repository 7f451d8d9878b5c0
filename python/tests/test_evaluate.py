"""The evaluation protocol and the learner's policy files, against `launcher eval` and an
independent numpy forward pass."""

import pathlib
import re

import numpy as np
import pytest

import mpcnav

from conftest import OBS, cli_error_line, random_weights, run_cli, write_random_policy

def numpy_mean_action(layers, obs):
    (w1, b1), (w2, b2), (wm, bm), _ = layers
    h = np.maximum(w1 @ obs + b1, 0)
    h = np.maximum(w2 @ h + b2, 0)
    return np.tanh(wm @ h + bm)


def test_a_policy_file_acts_as_an_independent_forward_pass(tmp):
    path = write_random_policy(tmp / "policy.bin", seed=4)
    policy = mpcnav.load_policy(path)
    assert (policy.version, policy.updates) == (3, 1234)
    layers = random_weights(4)
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs = rng.uniform(-1, 1, OBS).astype(np.float32)
        np.testing.assert_allclose(policy(obs), numpy_mean_action(layers, obs), atol=2e-6)
    # A checkpoint directory means its policy.bin.
    np.testing.assert_array_equal(mpcnav.load_policy(tmp)(obs), policy(obs))


def launcher_rates(policy_path, world):
    out = run_cli("launcher", "eval", "--checkpoint", str(policy_path), "--world", world).stdout
    row = next(line for line in out.splitlines() if f"| {world} |" in line)
    cells = [c.strip() for c in row.strip("|").split("|")]
    return int(cells[2]), [float(c) for c in cells[3:6]]


TRAINED = pathlib.Path(__file__).parent / "data" / "mpc_sac-static-seed3"


@pytest.mark.parametrize("world", ["static", "dynamic", "unseen"])
@pytest.mark.parametrize("which", ["trained", "random"])
def test_evaluate_gives_the_rates_of_launcher_eval(tmp, world, which):
    path = TRAINED if which == "trained" else write_random_policy(tmp / "policy.bin", seed=2)
    goals, cli = launcher_rates(path, world)
    report = mpcnav.evaluate(mpcnav.load_policy(path), world)
    assert report["seed"] == mpcnav.EVAL_SEED == 12345
    assert len(report["goals"]) == goals == 70
    ours = [round(100 * report[k], 1) for k in ("success_rate", "collision_rate", "timeout_rate")]
    assert ours == cli
    assert abs(sum(ours) - 100) < 0.2


def test_the_trained_policy_scores_its_recorded_evaluation():
    """The checkpoint's own run recorded 71.4 / 7.1 / 21.4 % on static (python/tests/data)."""
    report = mpcnav.evaluate(mpcnav.load_policy(TRAINED / "policy.bin"), "static")
    assert [round(100 * report[k], 1) for k in ("success_rate", "collision_rate", "timeout_rate")] == [
        71.4, 7.1, 21.4]
    assert mpcnav.load_policy(TRAINED).updates == 99_000


def test_a_python_callable_is_evaluated_like_the_native_policy(tmp):
    path = write_random_policy(tmp / "policy.bin", seed=5)
    policy = mpcnav.load_policy(path)
    native = mpcnav.evaluate(policy, "static", seed=7)
    calls = []

    def wrapped(obs):
        calls.append(obs.shape)
        return list(policy(obs))

    assert mpcnav.evaluate(wrapped, "static", seed=7) == native
    assert calls and set(calls) == {(24,)}
    assert mpcnav.evaluate(policy, "static", seed=8)["goals"] != native["goals"]


def test_a_callable_that_raises_propagates_its_exception():
    def broken(obs):
        raise RuntimeError("policy exploded")

    with pytest.raises(RuntimeError, match="policy exploded"):
        mpcnav.evaluate(broken, "static")
    with pytest.raises(ValueError, match="action must be 2 numbers"):
        mpcnav.evaluate(lambda obs: [0.1, 0.2, 0.3], "static")
    with pytest.raises(ValueError, match="action\\[0\\] is NaN"):
        mpcnav.evaluate(lambda obs: [float("nan"), 0.0], "static")
    with pytest.raises(ValueError, match="a Policy .* or a callable"):
        mpcnav.evaluate(42, "static")


def test_bad_policy_files_raise_the_clis_message(tmp):
    bad = tmp / "policy.bin"
    bad.write_bytes(b"not a policy at all, just some bytes here")
    with pytest.raises(ValueError) as e:
        mpcnav.load_policy(bad)
    cli = cli_error_line(run_cli("launcher", "eval", "--checkpoint", str(bad), check=False))
    assert str(e.value) in cli and "bad magic" in str(e.value)
    with pytest.raises(OSError, match="No such file"):
        mpcnav.load_policy(tmp / "missing.bin")
    short = write_random_policy(tmp / "short.bin", seed=1)
    short.write_bytes(short.read_bytes()[:-8])
    with pytest.raises(ValueError, match=re.escape(str(short))):
        mpcnav.load_policy(short)
