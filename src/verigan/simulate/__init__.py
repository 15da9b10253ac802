"""Simulation: closed-loop trajectories with rendered vs generated observations."""

from verigan.simulate.trajectories import PAPER_COEFFS as PAPER_COEFFS
from verigan.simulate.trajectories import Trajectories as Trajectories
from verigan.simulate.trajectories import generated_observer as generated_observer
from verigan.simulate.trajectories import rendered_observer as rendered_observer
from verigan.simulate.trajectories import simulate as simulate
