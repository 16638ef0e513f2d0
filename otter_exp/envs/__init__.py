"""The tabletop manipulation world: catalog, scenes, tasks and suites, experts, TorchRL envs."""
