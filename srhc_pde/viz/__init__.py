"""Views for Foxglove (the ``viz`` extra): the channels (:mod:`srhc_pde.viz.scene`) and MCAP files
of plans and missions (:mod:`srhc_pde.viz.mcapfile`); robot logs as MCAP are
:mod:`srhc_pde.lab.mcaplog`, the live view :mod:`srhc_pde.live`."""

from .mcapfile import RUN_GAP_S, run_commands, write_scene_mcap
from .scene import COMMAND_SCHEMA, OUTCOME_SCHEMA, TOPICS, SceneChannels, field_topic

__all__ = ["write_scene_mcap", "run_commands", "SceneChannels", "TOPICS", "COMMAND_SCHEMA", "OUTCOME_SCHEMA",
           "RUN_GAP_S", "field_topic"]
