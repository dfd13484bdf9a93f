"""Per-agent and per-env dims of grid cells under the per-agent interface, for benchmarks on synthetic batches."""

from __future__ import annotations


def grid_dims(cells: list[tuple[str, str]]) -> tuple[dict, dict, dict]:
    from ..grid.config import load_grid
    from ..grid.make import cell_dims

    grid = load_grid()
    agent_dims, env_dims, action_dims = {}, {}, {}
    for agent in sorted({a for a, _ in cells}):
        d = cell_dims(grid, agent, next(e for a, e in cells if a == agent))
        agent_dims[agent], action_dims[agent] = d["agent_obs"], d["action"]
    for env in sorted({e for _, e in cells}):
        env_dims[env] = cell_dims(grid, next(a for a, e in cells if e == env), env)["env_obs"]
    return agent_dims, env_dims, action_dims
