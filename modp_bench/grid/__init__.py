"""The agent x environment grid: YAML loader, registered agents and envs, cell construction."""

from .config import AgentSpec, EnvSpec, Grid, cell_key, load_grid

__all__ = ["AgentSpec", "EnvSpec", "Grid", "cell_key", "load_grid"]
