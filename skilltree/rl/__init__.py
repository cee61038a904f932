"""Stage 2: hierarchical rollout, replay, and discrete SAC with a skill prior."""
