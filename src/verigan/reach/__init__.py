"""Closed-loop reachability over cells: successor boxes, successor graph, P1 safe cells, P2 reachable sets.

``reach.p1.solve``, ``reach.p2.solve`` take a `SuccessorGraph`; `successors.from_table` builds it from
per-cell control bounds. Only ``reach.refine`` talks to the verifier (``verigan.optimize``).
"""

from verigan.reach.cells import BoundsFile as BoundsFile
from verigan.reach.cells import ControlTable as ControlTable
from verigan.reach.cells import Grid as Grid
from verigan.reach.cells import Partition as Partition
from verigan.reach.cells import load_bounds as load_bounds
from verigan.reach.dynamics import control_step as control_step
from verigan.reach.dynamics import substep as substep
from verigan.reach.dynamics import successor_boxes as successor_boxes
from verigan.reach.p1 import P1Result as P1Result
from verigan.reach.p2 import P2Result as P2Result
from verigan.reach.successors import SuccessorGraph as SuccessorGraph
from verigan.reach.successors import successor_graph as successor_graph
