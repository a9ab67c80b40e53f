"""check_env: the toy task passes; toy tasks each breaking one contract fail, naming it."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_env import Toy

from g2p_envs import testing
from g2p_envs.core import AutoReset, EpisodeStats, RewardParts
from g2p_envs.testing import EnvContractError, check_env


def test_the_toy_task_passes():
    check_env(Toy(num_actions=3, num_agents=2, length=2), num_steps=3)


def test_a_single_agent_toy_without_optional_hooks_passes():
    class Plain(Toy):
        """Offers neither fixed episodes nor its oracle: those checks do not apply."""

        has_eval_episodes = False
        has_oracle = False

        def reset_eval(self, index, params, split):
            raise AssertionError("check_env must not call reset_eval when it is not offered")

    env = Plain(length=2)
    assert not env.has_oracle and not env.has_eval_episodes
    check_env(env, num_steps=2)


def test_arguments_that_cannot_exercise_the_contracts_are_refused():
    with pytest.raises(ValueError, match="no episode of Toy ended in the 3 scripted steps"):
        check_env(Toy(length=50), num_steps=3)
    with pytest.raises(ValueError, match="no views"):
        check_env(Toy(), views=("depth",))
    with pytest.raises(ValueError, match=re.escape("int32[num_steps, 1]")):
        check_env(Toy(), actions=jnp.zeros((3, 2), jnp.int32))


# ---------------------------------------------------------------- broken toys, one contract each
class DeclaredSpecWrongDtype(Toy):
    """Declares uint8 pixels but renders float32 ones."""

    def observation_spec(self, name, params):
        if name == "pixels":
            return {"img": jax.ShapeDtypeStruct((self.num_agents, 12, 12, 1), jnp.uint8)}
        return super().observation_spec(name, params)

    def view(self, name, state, params):
        obs = super().view(name, state, params)
        return {"img": obs["img"].astype(jnp.float32)} if name == "pixels" else obs


class NoAgentAxis(Toy):
    """The grid view sums over agents: f32[K] instead of f32[num_agents, K]."""

    def view(self, name, state, params):
        obs = super().view(name, state, params)
        return {"vec": obs["vec"].sum(0)} if name == "grid" else obs


class SideEffectView(Toy):
    """The grid view reads a Python counter it bumps: fine eagerly, frozen under jit."""

    calls = 0

    def view(self, name, state, params):
        self.calls += 1
        obs = super().view(name, state, params)
        return {"vec": obs["vec"] + self.calls} if name == "grid" else obs


class RetracingStep(Toy):
    """reset's step counter is weakly typed, step's is not: every jitted step traces again."""

    def reset(self, key, params):
        state, ts = super().reset(key, params)
        return state.replace(t=jnp.asarray(0)), ts

    def step(self, key, state, action, params):
        state, ts = super().step(key, state, action, params)
        return state.replace(t=state.t.astype(jnp.int32)), ts


class StepOnlyMetric(Toy):
    """A metric that step reports and reset does not."""

    def step(self, key, state, action, params):
        state, ts = super().step(key, state, action, params)
        return state, ts.replace(metrics={**ts.metrics, "right": ts.reward_parts.success.mean()})


class StoredRandom(Toy):
    """The next cue comes from a generator held by the env, not from the key."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.rng = np.random.default_rng(0)

    def step(self, key, state, action, params):
        state, ts = super().step(key, state, action, params)
        cue = self.rng.integers(0, self.num_actions, (self.num_agents,))
        return state.replace(cue=jnp.asarray(cue, jnp.int32)), ts


class TeamRewardParts(Toy):
    """Reward parts summed over agents: f32[] instead of f32[num_agents]."""

    def step(self, key, state, action, params):
        state, ts = super().step(key, state, action, params)
        parts = RewardParts(*(p.sum() for p in ts.reward_parts[:3]))
        return state, ts.replace(reward_parts=parts)


class DtypeDrift(Toy):
    """step turns the float running count into an int one."""

    def step(self, key, state, action, params):
        state, ts = super().step(key, state, action, params)
        return state.replace(correct=state.correct.astype(jnp.int32)), ts


class NoViewNameCheck(Toy):
    """Any unknown name silently gets the pixels view."""

    def view(self, name, state, params):
        return super().view(name if name == "grid" else "pixels", state, params)


class NaNMetric(Toy):
    """success = right actions / steps, 0 / 0 at reset."""

    def _ts(self, parts, done, t, correct):
        ts = super()._ts(parts, done, t, correct)
        return ts.replace(metrics={"success": correct.mean() / t})


class FloatOracle(Toy):
    def oracle_action(self, state, params):
        return super().oracle_action(state, params).astype(jnp.float32)


class ShortCoordination(Toy):
    """coordination types for one agent's actions only, not the joint ones."""

    def coordination(self, state, params):
        return jnp.zeros((self.num_actions,), jnp.int32)


class UntypedCoordination(Toy):
    """A coordination type below -1."""

    def coordination(self, state, params):
        return jnp.full((self.num_actions ** self.num_agents,), -2, jnp.int32)


class DriftingEvalEpisodes(Toy):
    """reset_eval shifts its episodes by a Python counter: the same index, another episode."""

    shift = 0

    def reset_eval(self, index, params, split):
        self.shift += 1
        return super().reset_eval(index + self.shift, params, split)


BROKEN = [
    (DeclaredSpecWrongDtype, {}, testing.VIEW_SPEC, "float32"),
    (NoAgentAxis, {"num_agents": 2}, testing.AGENT_AXIS, "[4], not [2, ...]"),
    (SideEffectView, {}, testing.JIT, "view 'grid'"),
    (RetracingStep, {}, testing.TRACES, "state.env_state.t: ~int32[6] -> int32[6]"),
    (StepOnlyMetric, {}, testing.METRIC_KEYS, "only in step: ['right']"),
    (StoredRandom, {"num_agents": 3}, testing.DETERMINISM, "cue"),
    (TeamRewardParts, {"num_agents": 2}, testing.TIMESTEP, "reward_parts.success is float32[]"),
    (DtypeDrift, {}, testing.STATE, "correct"),
    (NoViewNameCheck, {}, testing.VIEW_NAME, "returned instead of raising"),
    (NaNMetric, {}, testing.FINITE, "success"),
    (FloatOracle, {}, testing.ORACLE, "float32[1], not int32[1]"),
    (DriftingEvalEpisodes, {}, testing.EVAL, "reset_eval(0), twice"),
    (ShortCoordination, {"num_agents": 2}, testing.COORDINATION, "int32[4], not int32[16]"),
    (UntypedCoordination, {}, testing.COORDINATION, "below -1"),
]


@pytest.mark.parametrize(("cls", "kw", "contract", "detail"), BROKEN,
                         ids=[b[0].__name__ for b in BROKEN])
def test_a_broken_toy_fails_naming_its_contract(cls, kw, contract, detail):
    with pytest.raises(EnvContractError) as err:
        check_env(cls(length=3, **kw))
    assert err.value.contract == contract
    message = str(err.value)
    assert f"{cls.__name__} breaks the env contract '{contract}'" in message
    assert detail in message, message


class LateFinalState(AutoReset):
    """Reports the fresh episode's state as the final one: the final observation is lost."""

    def step(self, key, state, action, params):
        state, ts = super().step(key, state, action, params)
        return state, ts.replace(final_state=state)


def test_a_broken_auto_reset_fails_naming_its_contract():
    def wrap(env, structure):
        return LateFinalState(EpisodeStats(env, structure))

    with pytest.raises(EnvContractError, match=re.escape(
            "'auto-reset': step 3, row 0: ts.final_state against the state the step reached")):
        check_env(Toy(length=3), wrap=wrap, num_steps=3)


def test_contract_errors_are_assertion_errors_with_every_contract_named():
    assert issubclass(EnvContractError, AssertionError)
    assert len(set(testing.CONTRACTS)) == len(testing.CONTRACTS) == 17
    assert {b[2] for b in BROKEN} | {testing.AUTO_RESET} <= set(testing.CONTRACTS)
