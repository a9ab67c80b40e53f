"""The host loop's finite-check and its strict-JSON metrics (resume and time limits are in
test_checkpoint.py)."""

import json

import jax.numpy as jnp
import pytest
from toy_env import REWARD, Toy

from g2p_envs.core import wrap_for_training
from g2p_jax import checkpoint
from g2p_jax.errors import NonFiniteError
from g2p_jax.networks import NetConfig
from g2p_jax.ppo import PPOConfig
from g2p_jax.routines import TrainConfig
from g2p_jax.runner import dumps, nonfinite_message, run


class NaNCue(Toy):
    """The toy task whose grid view is NaN: every loss of a learner reading it is NaN."""

    def view(self, name, state, params):
        obs = super().view(name, state, params)
        return {"vec": obs["vec"] * jnp.nan} if name == "grid" else obs


def _config():
    return TrainConfig(
        routine="expert", total_steps=16 * 8 * 3 * 4, view="grid", num_envs=16, rollout_len=8,
        net=NetConfig(encoder="mlp", num_actions=4, vector_keys=("vec",), hidden_size=16),
        num_chunks=4, eval_fracs=(1.0,), ppo=PPOConfig(lr=1e-3))


def test_a_non_finite_chunk_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    cfg, out = _config(), str(tmp_path / "run")
    good = wrap_for_training(Toy(), REWARD)
    run(cfg, good, good.default_params, out, progress=False, max_chunks=1)
    # The same run resumed on an env gone bad: its second chunk's first update is NaN.
    bad = wrap_for_training(NaNCue(), REWARD)
    with pytest.raises(NonFiniteError) as err:
        run(cfg, bad, bad.default_params, out, progress=False)
    assert str(err.value) == (
        "expert: policy_loss is not finite at update 4 (chunk 2 of 4); stopped, checkpoint 1 "
        "is kept (lower the learning rate, or look for inputs that overflow)")
    assert checkpoint.all_steps(f"{out}/checkpoints") == [1]
    with open(f"{out}/metrics.jsonl") as f:
        assert [json.loads(line)["chunk"] for line in f] == [0]


def test_the_message_names_the_first_update_and_prefers_loss_terms():
    bad = {"approx_kl": 2, "grad_norm": 1, "params": 1, "value_loss": 1}
    assert nonfinite_message("gridtopix", bad, 0, 20, 0).startswith(
        "gridtopix: value_loss is not finite at update 2 (chunk 1 of 20); stopped, no "
        "checkpoint was written")
    assert nonfinite_message("r", {"params": 0, "grad_norm": 0}, 3, 20, 30).startswith(
        "r: grad_norm is not finite at update 31 (chunk 4 of 20); stopped, checkpoint 3 is kept")


def test_metrics_are_strict_json():
    text = dumps({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": -float("inf")}})
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": {"d": None}}
    assert "NaN" not in text and "Infinity" not in text
