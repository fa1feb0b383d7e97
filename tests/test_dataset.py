"""Rollouts as Minari datasets (inspect-env dataset) and behaviour cloning from them
(inspect-env train-bc)."""

from __future__ import annotations

import sys

import numpy as np
import pytest

minari = pytest.importorskip("minari")

from inspect_env.cli import main as cli  # noqa: E402
from inspect_env.training.bc import BC_IO, label_of  # noqa: E402
from inspect_env.training.policy_io import direct_action  # noqa: E402

DATASET = "inspect/test-admittance-v0"


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("minari")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MINARI_DATASETS_PATH", str(root))
        argv = ["dataset", "--id", DATASET, "--episodes", "2", "--seed", "7"]
        assert cli([*argv, "--perception", "surrogate", "--scenario", "paper-40"]) == 0
        yield root


def test_dataset_reads_back_with_minari(datasets, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(datasets))
    ds = minari.load_dataset(DATASET)
    assert ds.total_episodes == 2
    episodes = list(ds.iterate_episodes())
    assert [e.id for e in episodes] == [0, 1]
    for ep in episodes:
        n = ep.actions.shape[0]
        assert n == 450  # paper-40 is 15 s at 30 Hz
        assert ep.observations["error_cam"].shape == (n + 1, 3)
        assert ep.infos["error_deg"].shape == (n + 1,)
        assert ep.truncations[-1] and not ep.terminations.any()
        # the reference controller converges: the recorded true error ends under 1 deg
        assert ep.infos["error_deg"][0] > 30 and ep.infos["error_deg"][-1] < 1.0
    assert ds.spec.env_spec.id == "InspectSurfaceLite-v1"
    assert ds.spec.env_spec.kwargs["perception_model"] == "surrogate"
    assert ds.spec.env_spec.max_episode_steps is None  # make_timed's episode_s cuts episodes


def test_recovered_env_replays_the_recording(datasets, monkeypatch):
    """The spec inside the dataset rebuilds the env the data came from: replaying the recorded
    actions from the recorded seed gives the recorded observations, bit for bit."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(datasets))
    ds = minari.load_dataset(DATASET)
    ep = next(ds.iterate_episodes())
    env = ds.recover_environment()
    obs, _ = env.reset(seed=7)
    np.testing.assert_array_equal(obs["error_cam"], ep.observations["error_cam"][0])
    for t in range(60):
        obs, *_ = env.step(ep.actions[t])
        np.testing.assert_array_equal(obs["error_cam"], ep.observations["error_cam"][t + 1])
        np.testing.assert_array_equal(obs["tcp_pose_base"], ep.observations["tcp_pose_base"][t + 1])


def test_existing_dataset_refused_without_overwrite(datasets, monkeypatch, capsys):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(datasets))
    argv = ["dataset", "--id", DATASET, "--episodes", "1", "--perception", "surrogate"]
    assert cli(argv) == 2
    assert "exists" in capsys.readouterr().err


def test_dataset_without_minari_names_the_extra(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "minari", None)  # import minari raises ImportError
    assert cli(["dataset", "--id", "x/y-v0", "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "pip install 'inspect-env[data]'" in err


@pytest.mark.parametrize("seed", range(5))
def test_bc_label_inverts_the_direct_action_map(seed):
    """label_of is the inverse of policy_io.direct_action where no clip acts."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-0.5, 0.5, 6)
    env_a = direct_action(a, BC_IO)
    np.testing.assert_allclose(label_of(env_a), a, atol=1e-6)


def test_train_bc_writes_a_policy_eval_loads(datasets, tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    from inspect_env.training.policies import read_run_config, resolve_policy

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(datasets))
    out = tmp_path / "bc.zip"
    argv = ["train-bc", DATASET, "--out", str(out), "--epochs", "3", "--val-fraction", "0.5"]
    assert cli(argv) == 0
    loss = np.loadtxt(tmp_path / "bc_loss.csv", delimiter=",", skiprows=1)
    assert loss.shape == (3, 3) and loss[-1, 1] < loss[0, 1]  # the fit learns
    rc = read_run_config(out)
    assert rc["behaviour_cloning"]["episodes_train"] == 1
    assert rc["env_id"] == "InspectSurfaceLite-v1" and rc["policy_io"] == BC_IO.as_dict()
    ds = minari.load_dataset(DATASET)
    ep = next(ds.iterate_episodes())
    policy = resolve_policy(str(out)).make(None, 1 / 30)
    a = policy.act({k: v[0] for k, v in ep.observations.items()})
    assert a.shape == (6,) and np.all(np.isfinite(a))


def test_train_bc_refuses_a_missing_dataset(tmp_path, monkeypatch, capsys):
    pytest.importorskip("stable_baselines3")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert cli(["train-bc", "no/such-v0", "--out", str(tmp_path / "m.zip")]) == 2
    assert "cannot be loaded" in capsys.readouterr().err


def test_teleop_trials_write_a_dataset(tmp_path, monkeypatch):
    """Scripted teleop trials (inspect-env teleop --dataset): one episode per trial that ran,
    the operator's commanded twist as the action, truncated where SPACE ended it."""
    from inspect_env.evaluation.dataset import write_teleop_dataset
    from inspect_env.evaluation.teleop_session import KEY_ENTER, KEY_SPACE, TeleopSession

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    clock = [0.0]
    s = TeleopSession(True, noise="ideal", trials=2, clock=lambda: clock[0], record_steps=True)
    for _ in range(2):
        s.press(KEY_ENTER)
        for _ in range(30):  # 1 s, assisted: the controller aligns
            clock[0] += s.dt_s
            s.step()
        s.press(KEY_SPACE)
    assert [r.end.value for r in s.records] == ["done", "done"]
    ds = write_teleop_dataset(s, "inspect/teleop-test-v0")
    episodes = list(ds.iterate_episodes())
    assert [e.actions.shape for e in episodes] == [(30, 6), (30, 6)]
    assert [int(e.infos["error_deg"].size) for e in episodes] == [31, 31]
    assert all(e.truncations[-1] and not e.terminations.any() for e in episodes)
    assert episodes[0].infos["error_deg"][-1] < episodes[0].infos["error_deg"][0]
    assert ds.spec.env_spec.kwargs["preset"] == "paper"
