"""``kresl eval``: the paper's evaluation protocol, batched (all episodes of a terrain run side by side).

* :mod:`~kresl_warp.evaluation.plan` — where each episode starts and the targets it must reach
  (4 start locations x 5 targets placed across the obstacle);
* :mod:`~kresl_warp.evaluation.tracker` — per-env episode bookkeeping on the device (reward/step,
  targets, falls, a time limit per target);
* :mod:`~kresl_warp.evaluation.runners` — the three controllers behind one ``step()``: the MPC
  expert, the kernel alone, the kernel plus the residual agent;
* :mod:`~kresl_warp.evaluation.protocol` — terrain evaluation, push sweep, tables, JSON/markdown and plots;
* :mod:`~kresl_warp.evaluation.video` — mp4 rollouts.
"""
