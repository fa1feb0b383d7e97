"""Re-evaluating in the (calibrated) sim: the paper's controller on one scenario's scene."""

from __future__ import annotations


def sim_convergence_s(
    scenario: str, seed: int, duration_s: float, calibration: str | None = None
) -> float:
    """Convergence time [s] of ``AdmittancePolicy`` in the image-free sim env of ``scenario``
    reset with ``seed`` (``envs.metrics.convergence_time_s``; inf if it did not converge
    within ``duration_s``), with the ``calibration`` file if given."""
    from inspect_env.controllers.policy import AdmittancePolicy
    from inspect_env.envs.env import InspectSurfaceEnv
    from inspect_env.envs.metrics import convergence_time_s
    from inspect_env.scene.scenarios import get_scenario

    kwargs = get_scenario(scenario).env_kwargs("d405", False)
    env = InspectSurfaceEnv(**kwargs, calibration=calibration)
    obs, info = env.reset(seed=seed)
    policy = AdmittancePolicy()
    policy.reset()
    t, e = [info["t_s"]], [info["error_deg"]]
    for _ in range(int(duration_s * env.cfg.ctrl_hz)):
        obs, _, _, _, info = env.step(policy.act(obs))
        t.append(info["t_s"])
        e.append(info["error_deg"])
    env.close()
    return convergence_time_s(t, e)
