"""Batched branch and bound over input boxes: certified maxima, and per-cell control bounds."""

from verigan.optimize.bab import OptimizeResult as OptimizeResult
from verigan.optimize.bab import maximize as maximize
from verigan.optimize.control import ControlBounds as ControlBounds
from verigan.optimize.control import cell_boxes as cell_boxes
from verigan.optimize.control import control_bounds as control_bounds
from verigan.optimize.search import Search as Search
