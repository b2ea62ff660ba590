# One held-out cell (docs/results/held_out_tasks.md, registered): a rule at a mode on a stage, or a component alone.
task: robot                    # auv | robot
stage: High                    # Low | Mid | High (ignored by the fallback alone)
rule: calf_and                 # calf_and | calf | multicalf_relative_lock | multicalf_relative | base | fallback
mode: balanced                 # conservative | guarded | moderate | balanced | high | almost_open (ignored alone)
out: docs/results/held_out_tasks/cells  # the cells' folder (relative to the launch folder: the repository root)
hydra:
  run:
    dir: outputs/held_out_cells/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/held_out_cells/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
