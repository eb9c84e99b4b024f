"""satavoid: reproducible pipeline for autonomous satellite collision avoidance."""

__version__ = "0.1.0"
ENV_ID = "satavoid/SatAvoid-v0"


def _register() -> None:
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a hard dependency
        return
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="satavoid.env.gym_env:SatAvoidEnv")


_register()
