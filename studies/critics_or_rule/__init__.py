"""Critics or rule: which of the rule's inputs makes Hopper fail (the arms, the critic diagnosis, their runner).
Writes ``docs/results/critics_or_rule.md`` and ``docs/results/critics_or_rule/``."""
