"""Where the MPC's control step goes on the CPU: cProfile of 600 steps of the stairs MPC (8 envs).

    python benchmarks/profile_mpc_step.py

The main job's MPC half (8 of the 16 stairs episodes) in one process, QPs in-process, after 100
warm-up steps; prints control steps/s and the top functions by own time (docs/results.md, "Main job").
"""
import cProfile, pstats, time, io
from kresl_warp.evaluation.plan import protocol_plan
from kresl_warp.evaluation.runners import make_runner
from kresl_warp.terrains.registry import make_terrain
terr = make_terrain("stairs", {})
plan = protocol_plan(terr, 16, seed=0).subset(0, 8)
r = make_runner("mpc", plan, "stairs", terr, kernel=None, policy=None, device="cpu", seed=0, workers=0, episode_s=60)
for k in range(100): r.step()
pr = cProfile.Profile(); t = time.time(); pr.enable()
for k in range(600): r.step()
pr.disable(); dt = time.time() - t
print(f"{600/dt:.1f} control steps/s, {dt/600*1e3:.2f} ms per step for 8 envs")
s = io.StringIO(); pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(14); print(s.getvalue()[:3500])
