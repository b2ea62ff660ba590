"""The CALF line's control tasks (Pendulum, the cart-pole swing-up): the published tasks and stages (``tasks``),
the registered cells and their runner (``cells``, ``run_cells``), the page (``page``), the bases' training and stage
selection (``train_base``, ``select_stages``) and the comparison of the first run with the re-run (``compare_runs``).
Writes ``docs/results/control_tasks.md`` and ``docs/results/control_tasks/``."""
