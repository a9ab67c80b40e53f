"""A toy task spec (on :class:`toy_env.Toy`) for the tests of the shared main and the
reproduction: its teacher routine is not called "expert", a routine name differs from its
library routine, and a task option makes a folder, so nothing in the library may assume
PointNav's names."""

from toy_env import REWARD, Toy

from g2p_jax.networks import NetConfig
from g2p_jax.routines import TrainConfig
from g2p_jax.tasks import Metric, PaperNumbers, RoutineSpec, TaskOption, TaskSpec

TOY_ROUTINES = {
    "grid_rl": RoutineSpec("expert", "grid"),
    "student": RoutineSpec("gridtopix", "pixels"),
    "oracle_il": RoutineSpec("gridtopix", "pixels", teacher="oracle", colour="tab:purple"),
}


def toy_train_config(routine, preset, steps, seed):
    spec = TOY_ROUTINES[routine]
    key = "vec" if spec.view == "grid" else "img"
    # 10 chunks of one update of 8 envs x 8 steps: evaluations at 10% and 100%.
    return TrainConfig(routine=spec.routine, teacher=spec.teacher, view=spec.view,
                       total_steps=steps or preset, num_envs=8, rollout_len=8,
                       net=NetConfig(encoder="mlp", num_actions=4, vector_keys=(key,),
                                     hidden_size=8),
                       num_chunks=10, eval_fracs=(0.1, 1.0), seed=seed)


def toy_spec(**changes):
    built = []

    def make_env(world, options):
        built.append(options)
        return Toy(length=options["length"], **world)

    fields = dict(
        name="toy", description="a toy task", make_env=make_env,
        world_presets={"test": {"num_actions": 4}}, learner_presets={"test": 8 * 8 * 10},
        net_config=lambda view, preset: NetConfig(encoder="mlp", num_actions=4),
        train_config=toy_train_config, reward_structures={"terminal": REWARD},
        routines=TOY_ROUTINES,
        metrics=(Metric("right", "success", label="Right", scale=100.0, ylim=(0.0, 1.0)),
                 Metric("right_at_end", "success", fmt=".3f", at=("@100%",), plot=False)),
        title="Toy {preset}, length {length}", caption="Toy, {preset}, {device}.",
        default_preset="test", default_reward="terminal", groups={"main": ("grid_rl", "student")},
        teacher_routine="grid_rl",
        options=(TaskOption("length", int, 8, "episode length", path="len{}",
                            check=lambda v: None if v > 0 else "--length must be positive"),),
        paper=PaperNumbers(by="length", values={(8, "student"): {"right": (12.5, "n/a")}}),
    )
    fields.update(changes)
    return TaskSpec(**fields), built


