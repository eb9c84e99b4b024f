"""Environment front-ends over the batched physics core (registration: satavoid/__init__)."""

from satavoid import ENV_ID

__all__ = ["ENV_ID"]
