"""K policies: the rule over more than two components on Hopper and Pendulum (runner and page writer).
Writes ``docs/results/k_policies.md``."""
