"""netem: per-link time-varying delays for the agents' messages.

The pure parts (``profiles``, ``links``, ``impair``, ``scheduler``, ``config``)
import neither Zenoh nor any control code; ``proxy`` and ``stress`` are the
network side, over :class:`mascore.bus.Bus`.
"""
