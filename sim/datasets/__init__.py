"""Training data from the simulator: pose scans and scene graphs, sharded on disk.

:mod:`sim.datasets.pose` and :mod:`sim.datasets.scene` document their shard formats;
:mod:`sim.datasets.shards` the manifest, resuming and the readers (``iter_shards``,
``load_shard``, ``completed_shards``); :mod:`sim.datasets.build` the kinds behind
``recompose dataset build pose|scene|segmentation``.
"""
