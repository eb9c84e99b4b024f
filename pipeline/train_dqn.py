"""Stage train_dqn: DQN on SatAvoidVecEnv -> models/dqn/ (see satavoid.training.cli)."""

from satavoid.training.cli import main

if __name__ == "__main__":
    main("dqn")
