"""The live viewer of a scan (``recompose view``, ``recompose demo --viewer``; docs/viewer.md).

:mod:`.entities` turns the loop's messages into rerun entities (no Zenoh), :mod:`.sinks` opens the
recording and its outputs (a ``.rrd`` file, the native viewer, the web viewer), and :mod:`.live`
subscribes to a robot's topics and feeds one into the other.
"""
