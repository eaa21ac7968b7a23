"""Agent APIs over the simulator: the batched array env (used by the planner) and the PettingZoo ParallelEnv."""
