"""satavoid: reproducible pipeline for autonomous satellite collision avoidance."""

# first, before anything imports numpy or torch: one SIMD level on every x86-64 CPU
from satavoid import simd as _simd

_simd.pin()

__version__ = "0.1.0"
ENV_ID = "satavoid/SatAvoid-v0"


# SatAvoidEnv.metadata, here so that gymnasium.make sees the render modes on the entry point
# (it applies RenderCollection for render_mode="rgb_array_list") without importing the env
ENV_METADATA = {"render_modes": ["rgb_array"], "render_fps": 10}


def make_env(params=None, **kwargs):
    """The SatAvoidEnv behind `gymnasium.make(ENV_ID, params=..., **kwargs)`.

    `params`: a `satavoid.config.Params`, a params file path, or None for `load_params()`
    (./params.yaml, else the source checkout's params.yaml, else the defaults packaged with
    satavoid). Other keyword arguments go to `satavoid.env.gym_env.SatAvoidEnv`
    (reward_set, split, stage, render_mode). Made this way there is no TimeLimit wrapper:
    the env ends its episodes itself at params env.max_steps."""
    from satavoid.config import resolve_params
    from satavoid.env.gym_env import SatAvoidEnv

    return SatAvoidEnv(resolve_params(params), **kwargs)


def _make_registered_env(params=None, **kwargs):
    """gymnasium.make's entry point: make_env, plus a warning when the params' episodes are
    longer than the registered max_episode_steps (gymnasium's TimeLimit would cut them; it
    cannot be seen from here whether make was given max_episode_steps=)."""
    import gymnasium

    from satavoid.config import resolve_params
    from satavoid.env.gym_env import check_time_limit

    params = resolve_params(params)
    registered = gymnasium.spec(ENV_ID).max_episode_steps
    check_time_limit(params, registered, registered)
    return make_env(params, **kwargs)


_make_registered_env.metadata = ENV_METADATA


def _register_env() -> None:
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a hard dependency
        return
    if ENV_ID not in gymnasium.registry:
        from satavoid.config import EnvConfig

        # the TimeLimit gymnasium.make applies: the default params' episode length (the env
        # itself ends an episode at its params' env.max_steps: docs/env.md, "Episodes and
        # the time limit")
        gymnasium.register(id=ENV_ID, entry_point="satavoid:_make_registered_env",
                           vector_entry_point="satavoid.env.gym_vector:SatAvoidVectorEnv",
                           max_episode_steps=EnvConfig().max_steps)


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
