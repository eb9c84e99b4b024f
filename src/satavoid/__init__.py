"""satavoid: reproducible pipeline for autonomous satellite collision avoidance."""

__version__ = "0.1.0"
ENV_ID = "satavoid/SatAvoid-v0"


def make_env(params=None, **kwargs):
    """The SatAvoidEnv behind `gymnasium.make(ENV_ID, params=..., **kwargs)`.

    `params`: a `satavoid.config.Params`, a params file path, or None for `load_params()`
    (./params.yaml, else the source checkout's params.yaml, else the defaults packaged with
    satavoid). Other keyword arguments go to `satavoid.env.gym_env.SatAvoidEnv`
    (reward_set, split, stage)."""
    from satavoid.config import resolve_params
    from satavoid.env.gym_env import SatAvoidEnv

    return SatAvoidEnv(resolve_params(params), **kwargs)


def _register_env() -> None:
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a hard dependency
        return
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="satavoid:make_env")


def _offline_astropy() -> None:
    """Never let astropy download IERS tables mid-run: results must not depend on the network
    (the bundled IERS-B tables are used; offline machines would stall ~15 s per attempt)."""
    try:
        from astropy.utils import iers

        iers.conf.auto_download = False
        iers.conf.auto_max_age = None
    except ImportError:  # pragma: no cover
        pass


_register_env()
_offline_astropy()
