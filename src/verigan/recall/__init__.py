"""Recall: certified distances from real images to the generator's images, and recall curves."""

from verigan.recall.curves import extremes as extremes
from verigan.recall.curves import radii as radii
from verigan.recall.curves import recall_curve as recall_curve
from verigan.recall.distance import RECALL_SEARCH as RECALL_SEARCH
from verigan.recall.distance import Distances as Distances
from verigan.recall.distance import RecallResult as RecallResult
from verigan.recall.distance import SampledDistances as SampledDistances
from verigan.recall.distance import certified_distance as certified_distance
from verigan.recall.distance import latent_box as latent_box
from verigan.recall.distance import sampled_distance as sampled_distance
