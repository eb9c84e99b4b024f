"""Stage train_ppo: PPO on SatAvoidVecEnv -> models/ppo/ (see satavoid.training.cli)."""

from satavoid.training.cli import main

if __name__ == "__main__":
    main("ppo")
