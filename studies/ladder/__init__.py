"""The Hopper ladder and the paper-like pairs: TD3/PPO snapshots at rising returns, the pairs nearest the paper's
setting, and the map of where the combination pays.
Writes ``docs/results/ladder.md`` and ``docs/results/when_it_pays.md``."""
