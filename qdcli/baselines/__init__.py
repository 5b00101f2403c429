"""Deep-RL baselines on our maps through the Gymnasium environments (qdcli.envs).

`qd baseline --algo ppo|dqn` trains a stable-baselines3 agent (the optional extra
`qdcli[baselines]`) and writes the same run folder as `qd train`: run.toml, and per seed
episodes.parquet and evals.parquet with the same schema, so `qd plot` and `qd summary`
put it beside qd's own agents. See `sb3.py`.
"""
