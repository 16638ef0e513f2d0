"""The tabletop manipulation world: catalog, scenes, tasks and suites, experts, TorchRL envs.

``make_env`` / ``make_batched_env`` are the entry points the pipeline uses; ``list_suites`` /
``get_suite`` name the task suites. TorchRL is imported only when an env is made, so the scene and
tasks stay importable (and fast) for the encoder's corpus generator.
"""

from otter_exp.envs.tasks import get_suite, list_suites


def make_env(*args, **kwargs):
    from otter_exp.envs.torchrl_env import make_env as _make_env

    return _make_env(*args, **kwargs)


def make_batched_env(*args, **kwargs):
    from otter_exp.envs.torchrl_env import make_batched_env as _make_batched_env

    return _make_batched_env(*args, **kwargs)


make_env.__doc__ = "See otter_exp.envs.torchrl_env.make_env."
make_batched_env.__doc__ = "See otter_exp.envs.torchrl_env.make_batched_env."

__all__ = ["make_env", "make_batched_env", "get_suite", "list_suites"]
