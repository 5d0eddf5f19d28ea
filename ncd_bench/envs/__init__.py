"""Gymnasium environments. ``NCDGrasp-v0`` is registered when :mod:`ncd_bench` is imported;
``gymnasium.make("ncd_bench:NCDGrasp-v0")`` imports the package itself."""

from __future__ import annotations


def register_envs() -> None:
    """Register ``NCDGrasp-v0`` with Gymnasium (idempotent)."""
    from gymnasium.envs.registration import register, registry

    if "NCDGrasp-v0" not in registry:
        register(
            id="NCDGrasp-v0",
            entry_point="ncd_bench.envs.ncd_grasp:NCDGraspEnv",
            # Truncation comes from the env's own attempt budget (the task's protocol).
            disable_env_checker=False,
        )
