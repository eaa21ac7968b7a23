"""cavshield.env: vectorised multi-agent highway simulator, V2V layer, scenarios and metrics."""

try:  # ``gymnasium.make("cavshield/Freeway-v0")`` after ``import cavshield.env`` (gymnasium is in the [sim] extra)
    from cavshield.env.agents.gym_env import register_envs as _register_envs
except ModuleNotFoundError as _error:
    if _error.name != "gymnasium":
        raise
else:
    _register_envs()
