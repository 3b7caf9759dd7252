"""ULC training: batched MuJoCo env, rewards, curriculum, PPO with rsl-rl, export."""
