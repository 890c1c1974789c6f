"""The fusion service: the robot's memory (paper §3, §4.1; docs/architecture.md).

Frames come in (:mod:`.intake`), their instance detections are tracked into per-object partial
clouds (:mod:`.association`, :mod:`.objects`, :mod:`.object_cloud`), their points build the 2D
occupancy grid (:mod:`.occupancy`) from which the room layout is estimated (:mod:`.layout`);
:mod:`.scene` composes them into the scene state published after every view, :mod:`.checkpoint`
keeps it across restarts, and :mod:`.service` wires it to Zenoh. :mod:`.dense` is the optional
dense TSDF a reconstruction-oriented baseline keeps.
"""
