"""Predator-prey: how well can a student see what its grid expert acts on? An offline probe.

The grid expert (a run folder, e.g. ``runs/predator_prey/cpu-1m/n6/shaped/expert/seed0``) plays
its own sampled actions on ``--envs`` training episodes; every visited state and the expert's
action probabilities there are stored. Students are then fitted to those probabilities by the
GridToPix loss (:func:`g2p_jax.distill.cross_entropy`) for ``--updates`` minibatches, each
student seeing its own view of the same states:

- ``grid``: the expert's MLP on the full grid vector (what a perfect perception would reach);
- ``grid-noveloc``: the same MLP with every velocity in the vector zeroed (what one frame of
  pixels cannot show: the grid vector's own and prey velocities);
- ``pixels-<S>-<widths>``: the task's CNN on an S x S top-down image of the same state.

For each student it reports the held-out cross-entropy, its KL to the expert (cross-entropy
less the expert's entropy), the agreement of the argmax actions, and the team reward of the
fitted student on the task's fixed evaluation episodes (behaviour cloning: no DAgger, so this
is a lower bound of what the distribution shift allows). The expert's own score is the first
row. Output: ``<out>/probe.json`` and ``<out>/probe.md``.

    python experiments/predator_prey_probe.py runs/predator_prey/cpu-1m/n6/shaped/expert/seed0 \\
        --out results/predator_prey/diagnosis/student-probe-n6-shaped
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import optax

from g2p_envs.core import wrap_for_training
from g2p_envs.predator_prey import REWARD_STRUCTURES, PredatorPrey
from g2p_jax.checkpoint import load_policy
from g2p_jax.distill import cross_entropy
from g2p_jax.evaluate import make_evaluate, summarize
from g2p_jax.experiment import device_name
from g2p_jax.networks import NetConfig, init_params, initial_carry, make_policy
from g2p_jax.optim import make_optimizer
from g2p_jax.rollout import env_view, fold_agents
from g2p_tasks import TASKS


class ProbeEnv(PredatorPrey):
    """Predator-prey with one more view, ``grid-noveloc``: the grid vector with its velocity
    entries (own velocity, the prey's velocities) set to 0."""

    view_names = ("grid", "pixels", "grid-noveloc")

    def view(self, name: str, state, params) -> dict:
        if name != "grid-noveloc":
            return super().view(name, state, params)
        vec = self.vector_obs(state)
        p = self.num_prey
        size = vec.shape[-1]
        mask = jnp.ones(size, vec.dtype).at[:2].set(0.0).at[size - 2 * p:].set(0.0)
        return {"vec": vec * mask}


def collect(env, expert, expert_params, num_envs: int, steps: int, key: jax.Array):
    """``steps`` steps of ``num_envs`` auto-resetting episodes under the expert's sampled
    actions. Returns (states: the env's inner states, leaves [steps * num_envs, ...]; probs:
    f32[steps * num_envs, n, 5] the expert's action probabilities in them)."""
    env_params = env.default_params
    n = env.num_agents
    carry0 = initial_carry(expert, num_envs, n)

    def step(carry, key):
        state = carry
        k_act, k_step = jax.random.split(key)
        obs = jax.tree.map(fold_agents, env_view(env, "grid", state, env_params))
        _, pi, _ = expert.apply(expert_params, obs, carry0, jnp.ones((num_envs * n,), bool))
        action = pi.sample(seed=k_act).reshape(num_envs, n)
        probs = pi.probs.reshape(num_envs, n, -1)
        keys = jax.random.split(k_step, num_envs)
        nxt, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, state, action, env_params)
        return nxt, (env.unwrap_state(state), probs)

    k_reset, k_run = jax.random.split(key)
    state, _ = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs),
                                                       env_params)
    _, (states, probs) = jax.lax.scan(step, state, jax.random.split(k_run, steps))
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), states)
    return flat, probs.reshape((-1,) + probs.shape[2:])


@dataclasses.dataclass
class Student:
    name: str
    view: str
    image_size: int | None
    net: NetConfig


def fit(student: Student, world, train, test, updates: int, batch_states: int, lr: float,
        key: jax.Array, eval_key: jax.Array, progress: bool = True) -> dict:
    """Fits ``student`` to the expert's probabilities on ``train`` = (states, probs); scores it
    on ``test`` and on the fixed val episodes."""
    cfg = world if student.image_size is None else dataclasses.replace(
        world, image_size=student.image_size)
    env = ProbeEnv(cfg)
    env_params = env.default_params
    n = env.num_agents
    network = make_policy(student.net)
    k_init, k_train = jax.random.split(key)
    params = init_params(network, k_init, env.observation_spec(student.view, env_params))
    opt = make_optimizer(lr, 1e-5, 0.5)
    opt_state = opt.init(params)
    carry = initial_carry(network, batch_states, n)
    start = jnp.ones((batch_states * n,), bool)

    def loss_fn(params, states, probs):
        obs = jax.tree.map(fold_agents, env_view(env, student.view, states, env_params))
        _, pi, _ = network.apply(params, obs, carry, start)
        target = fold_agents(probs)
        ce = cross_entropy(target, pi.logits).mean()
        agree = (pi.mode() == target.argmax(-1)).astype(jnp.float32).mean()
        return ce, agree

    @jax.jit
    def update(params, opt_state, key):
        idx = jax.random.randint(key, (batch_states,), 0, train[1].shape[0])
        states, probs = jax.tree.map(lambda x: x[idx], train)
        (ce, agree), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, states, probs)
        upd, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, upd), opt_state, ce, agree

    @jax.jit
    def score(params, states, probs):
        return loss_fn(params, states, probs)

    def held_out(params):
        total, agree, count = 0.0, 0.0, 0
        for i in range(0, test[1].shape[0] - batch_states + 1, batch_states):
            s, p = jax.tree.map(lambda x, i=i: x[i:i + batch_states], test)
            ce, ag = score(params, s, p)
            total, agree, count = total + float(ce), agree + float(ag), count + 1
        return total / count, agree / count

    t0 = time.perf_counter()
    curve = []
    keys = jax.random.split(k_train, updates)
    for u in range(updates):
        params, opt_state, ce, agree = update(params, opt_state, keys[u])
        if (u + 1) % max(1, updates // 10) == 0 or u + 1 == updates:
            test_ce, test_agree = held_out(params)
            curve.append({"update": u + 1, "train_ce": float(ce), "test_ce": test_ce,
                          "test_agreement": test_agree})
            if progress:
                print(f"  {student.name} {u + 1}/{updates}: train ce {float(ce):.3f}, test ce "
                      f"{test_ce:.3f}, agreement {test_agree:.3f} "
                      f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    fit_seconds = time.perf_counter() - t0
    evaluate = jax.jit(make_evaluate(wrap_for_training(env, REWARD_STRUCTURES["shaped"]),
                                     student.view, network, split="val"))
    scores = summarize(evaluate(params, env_params, eval_key))
    return {"name": student.name, "view": student.view, "image_size": student.image_size,
            "curve": curve, "fit_seconds": fit_seconds, "eval": scores}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("expert", help="the grid expert's run folder (or an exported policy)")
    p.add_argument("--out", required=True)
    p.add_argument("--n", type=int, default=6)
    p.add_argument("--preset", default="cpu-1m", help="the task preset of the world")
    p.add_argument("--envs", type=int, default=256, help="episodes collected at once")
    p.add_argument("--steps", type=int, default=100, help="steps collected per episode slot")
    p.add_argument("--updates", type=int, default=3000)
    p.add_argument("--batch-states", type=int, default=128, help="states per minibatch "
                   "(x n predators rows)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--students", nargs="+",
                   default=["grid", "grid-noveloc", "pixels-32-8,16,16", "pixels-32-32,64,64"],
                   help="grid, grid-noveloc, or pixels-<size>-<conv widths>")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    spec = TASKS["predator_prey"]
    preset = spec.learner_presets[args.preset]
    world = dataclasses.replace(spec.world_presets[args.preset], num_predators=args.n)

    students = []
    for name in args.students:
        if name in ("grid", "grid-noveloc"):
            students.append(Student(name, name, None, spec.net_config("grid", preset)))
        elif name.startswith("pixels-"):
            _, size, widths = name.split("-")
            net = dataclasses.replace(spec.net_config("pixels", preset),
                                      conv_widths=tuple(int(w) for w in widths.split(",")))
            students.append(Student(name, "pixels", int(size), net))
        else:
            p.error(f"unknown student {name!r}")
    loaded = load_policy(args.expert)
    if loaded.view != "grid":
        p.error(f"{args.expert} holds a {loaded.view} policy, not a grid expert")

    env = wrap_for_training(ProbeEnv(world), REWARD_STRUCTURES["shaped"])
    expert = make_policy(loaded.net)
    key = jax.random.PRNGKey(args.seed)
    k_train, k_test, k_eval, k_fit = jax.random.split(key, 4)
    t0 = time.perf_counter()
    train = jax.jit(collect, static_argnums=(0, 1, 3, 4))(env, expert, loaded.params,
                                                           args.envs, args.steps, k_train)
    test = jax.jit(collect, static_argnums=(0, 1, 3, 4))(env, expert, loaded.params,
                                                          max(args.envs // 4, 1), args.steps,
                                                          k_test)
    probs = test[1]
    entropy = float(-(probs * jnp.log(jnp.maximum(probs, 1e-12))).sum(-1).mean())
    print(f"collected {train[1].shape[0]} + {test[1].shape[0]} states "
          f"({time.perf_counter() - t0:.0f} s); expert entropy {entropy:.3f}", file=sys.stderr)
    evaluate = jax.jit(make_evaluate(env, "grid", expert, split="val"))
    expert_scores = summarize(evaluate(loaded.params, env.default_params, k_eval))
    rows = []
    for i, student in enumerate(students):
        rows.append(fit(student, world, train, test, args.updates, args.batch_states, args.lr,
                        jax.random.fold_in(k_fit, i), k_eval))
    out = {"expert": args.expert, "n": args.n, "preset": args.preset, "device": device_name(),
           "command": " ".join(["python", "experiments/predator_prey_probe.py",
                                *(argv if argv is not None else sys.argv[1:])]),
           "train_states": int(train[1].shape[0]), "test_states": int(test[1].shape[0]),
           "expert_entropy": entropy, "expert_eval": expert_scores, "students": rows}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "probe.json"), "w") as f:
        json.dump(out, f, indent=1)
    lines = [f"Student probe: n = {args.n}, preset {args.preset}, {out['device']}; "
             f"{out['train_states']} training states, {out['test_states']} held out, "
             f"{args.updates} updates of {args.batch_states} states.", "",
             f"`{out['command']}`", "",
             "| student | held-out CE | KL to expert | agreement | team reward (val) | "
             "collisions | fit time |", "|---|---|---|---|---|---|---|",
             f"| expert (entropy {entropy:.3f}) | - | - | - | "
             f"{expert_scores['team_return']:.1f} | {expert_scores['collisions']:.2f} | - |"]
    for r in rows:
        last = r["curve"][-1]
        lines.append(f"| {r['name']} | {last['test_ce']:.3f} | {last['test_ce'] - entropy:.3f} | "
                     f"{last['test_agreement']:.3f} | {r['eval']['team_return']:.1f} | "
                     f"{r['eval']['collisions']:.2f} | {r['fit_seconds']:.0f} s |")
    with open(os.path.join(args.out, "probe.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return out


if __name__ == "__main__":
    main()
