"""``kresl average`` / :func:`average_policies`: a model soup of fine-tunes of one policy."""

from __future__ import annotations

import pytest
import torch
from helpers import one_line_error
from typer.testing import CliRunner

from kresl_warp.cli.app import app
from kresl_warp.errors import BadInput
from kresl_warp.training.config import preset_config, rsl_rl_config
from kresl_warp.training.policy import average_policies, build_actor, load_policy, _write_policy

runner = CliRunner()


def _policy(path, seed: int, data: torch.Tensor | None = None, hidden=None):
    """A slim policy file of a random actor (seeded); its observation normaliser fed ``data``."""
    rcfg = rsl_rl_config(preset_config("fast", num_envs=2))
    if hidden is not None:
        rcfg["actor"]["hidden_dims"] = hidden
    torch.manual_seed(seed)
    actor = build_actor(rcfg, 54, 12)
    if data is not None:
        actor.obs_normalizer.train()
        for chunk in data.split(100):
            actor.obs_normalizer.update(chunk)
    return _write_policy(path, rcfg, actor.state_dict(), {"iteration": seed})


def _actions(path, obs):
    from tensordict import TensorDict

    with torch.no_grad():
        return load_policy(path)(TensorDict({"policy": obs}, batch_size=[obs.shape[0]]))


def test_soup_of_copies_is_the_policy_and_end_weights_pick_one(tmp_path):
    """The average of copies of one policy acts as that policy; weights (1, 0) and (0, 1) give the
    first and the second policy's actions; equal weights give the mean of every parameter."""
    obs = torch.randn(7, 54)
    a = _policy(tmp_path / "a.pt", 0, torch.randn(300, 54))
    b = _policy(tmp_path / "b.pt", 1, 2.0 + torch.randn(300, 54))
    torch.testing.assert_close(_actions(average_policies([a, a, a], tmp_path / "aaa.pt"), obs), _actions(a, obs))
    torch.testing.assert_close(_actions(average_policies([a, b], tmp_path / "a_.pt", [1, 0]), obs), _actions(a, obs))
    torch.testing.assert_close(_actions(average_policies([a, b], tmp_path / "_b.pt", [0, 3]), obs), _actions(b, obs))
    sa, sb = (torch.load(p, weights_only=True)["actor_state_dict"] for p in (a, b))
    mid = torch.load(average_policies([a, b], tmp_path / "ab.pt"), weights_only=True)
    for key in ("mlp.0.weight", "mlp.6.bias", "distribution.std_param"):
        torch.testing.assert_close(mid["actor_state_dict"][key], (sa[key] + sb[key]) / 2)
    assert [s["weight"] for s in mid["meta"]["averaged"]] == [0.5, 0.5]
    assert [s["iteration"] for s in mid["meta"]["averaged"]] == [0, 1]


def test_soup_normaliser_is_the_statistics_of_the_pooled_data(tmp_path):
    """Averaged with weights in proportion to their sample counts, two normalisers fed different
    data hold the mean and variance of the two data sets together (NumPy over the concatenation)."""
    x, y = torch.randn(400, 54) * 0.5 - 1.0, torch.randn(1200, 54) * 2.0 + 3.0
    a, b = _policy(tmp_path / "a.pt", 0, x), _policy(tmp_path / "b.pt", 1, y)
    soup = torch.load(average_policies([a, b], tmp_path / "ab.pt", [400, 1200]), weights_only=True)["actor_state_dict"]
    both = torch.cat([x, y]).double().numpy()
    torch.testing.assert_close(soup["obs_normalizer._mean"][0].double(), torch.from_numpy(both.mean(0)), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(soup["obs_normalizer._var"][0].double(), torch.from_numpy(both.var(0)), atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(soup["obs_normalizer._std"], soup["obs_normalizer._var"].sqrt())
    assert int(soup["obs_normalizer.count"]) == 1200


def test_soup_refuses_what_does_not_average(tmp_path):
    a = _policy(tmp_path / "a.pt", 0)
    other = _policy(tmp_path / "wide.pt", 1, hidden=[64, 64, 64])
    with pytest.raises(BadInput, match="different actors"):
        average_policies([a, other], tmp_path / "x.pt")
    with pytest.raises(BadInput, match="at least two"):
        average_policies([a], tmp_path / "x.pt")
    with pytest.raises(BadInput, match="weights must be"):
        average_policies([a, a], tmp_path / "x.pt", [float("nan"), 1.0])
    with pytest.raises(BadInput, match="3 weights for 2"):
        average_policies([a, a], tmp_path / "x.pt", [1, 1, 1])
    assert not (tmp_path / "x.pt").exists()


@pytest.mark.parametrize("extra, needle", [
    (["--weights", "1,x"], "--weights must be comma-separated numbers"),
    (["--weights", "1,-1"], "weights must be finite, >= 0"),
    (["--weights", "1"], "1 weights for 2 policies"),
])
def test_average_cli(tmp_path, extra, needle):
    a, b = _policy(tmp_path / "a.pt", 0), _policy(tmp_path / "b.pt", 1)
    out = tmp_path / "soup.pt"
    one_line_error(runner.invoke(app, ["average", str(a), str(b), "--out", str(out), *extra]), needle)
    assert not out.exists()
    one_line_error(runner.invoke(app, ["average", str(a), str(tmp_path / "none.pt"), "--out", str(out)]), "does not exist")
    r = runner.invoke(app, ["average", str(a), str(b), "--out", str(out)])
    assert r.exit_code == 0 and out.exists(), r.output
    assert "kresl average" in torch.load(out, weights_only=True)["meta"]["command"]
    one_line_error(runner.invoke(app, ["average", str(a), str(b), "--out", str(out)]), "--force")
