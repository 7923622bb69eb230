"""netem: per-link time-varying delays for the agents' messages.

The pure parts (``profiles``, ``links``, ``impair``, ``scheduler``, ``config``,
``wire``, ``errors``) import neither Zenoh nor any control code; ``bus``, ``proxy`` and
``stress`` are the network side.
"""
