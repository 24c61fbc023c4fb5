"""ved-data: raw human RGB-D demonstrations → embodiment-canonicalized LeRobot datasets.

The pipeline is a chain of cached stages (ingest → hands → masks → frames → actions →
canonical → export); see `ved_data.pipeline` for how they are run and `ved_data.workspace`
for where their artifacts live.
"""

__version__ = "0.1.0"
