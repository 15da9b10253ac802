"""The pipeline: a `Problem` (TOML or the embedded taxi default), a resumable result store, and `run`."""

from verigan.pipeline.problem import NetworkSource as NetworkSource
from verigan.pipeline.problem import Problem as Problem
from verigan.pipeline.problem import Settings as Settings
from verigan.pipeline.problem import embedded_problem as embedded_problem
from verigan.pipeline.problem import load_problem as load_problem
from verigan.pipeline.run import run as run
from verigan.pipeline.store import Store as Store
