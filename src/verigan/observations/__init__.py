"""Observations: the runway renderer, TinyTaxiNet's preprocessing and the dataset readers/writers.

The entry points are ``render.render(states, *, seed, params=None) -> (N, 8, 16)`` and
``preprocess.preprocess(images) -> (N, 8, 16)``; their modules share their names, so they are reached as
``from verigan.observations.render import render`` (re-exporting them here would hide the modules).
"""

from verigan.observations.datasets import read_h5 as read_h5
from verigan.observations.datasets import read_states_csv as read_states_csv
from verigan.observations.datasets import read_xplane_captures as read_xplane_captures
from verigan.observations.datasets import read_xplane_folder as read_xplane_folder
from verigan.observations.datasets import sample_states as sample_states
from verigan.observations.datasets import write_h5 as write_h5
from verigan.observations.preprocess import from_capture as from_capture
from verigan.observations.render import RendererParams as RendererParams
from verigan.observations.render import default_params as default_params
from verigan.observations.render import render_capture as render_capture
