"""Sound bounds of ReLU networks over batches of input boxes: interval, zonotope (DeepZ), linear (CROWN)."""

from verigan.bounds.base import ROUNDING_MARGIN as ROUNDING_MARGIN
from verigan.bounds.base import Bounds as Bounds
from verigan.bounds.base import Domain as Domain
from verigan.bounds.base import Layers as Layers
from verigan.bounds.interval import Interval as Interval
from verigan.bounds.linear import Enclosure as Enclosure
from verigan.bounds.linear import Linear as Linear
from verigan.bounds.linear import LinearBounds as LinearBounds
from verigan.bounds.linear import ObjectiveBound as ObjectiveBound
from verigan.bounds.linear import enclose as enclose
from verigan.bounds.linear import linear_bounds as linear_bounds
from verigan.bounds.linear import objective_upper as objective_upper
from verigan.bounds.output import output_bounds as output_bounds
from verigan.bounds.zonotope import Zonotope as Zonotope
