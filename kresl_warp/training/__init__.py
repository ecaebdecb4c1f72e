"""``kresl train`` by concern: :mod:`.config` (presets, ``train.json``, the rsl-rl dict),
:mod:`.policy` (policy I/O and export), :mod:`.plots` (metrics and learning curve); the runner (run
directory and PPO loop) is :mod:`kresl_warp.train`, which re-exports all of them."""
