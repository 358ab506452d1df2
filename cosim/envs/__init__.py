"""The paper's MDPs as PettingZoo ParallelEnvs (numpy only, no torch)."""
