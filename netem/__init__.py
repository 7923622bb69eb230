"""netem: per-link time-varying delays for the agents' messages, at run time.

The run description (links, delay profiles, impairments, faults) is the ``scenario``
package's; netem holds what happens at run time.  The pure parts (``impair``,
``scheduler``, ``faultplan``, ``config``, ``wiring``) import neither Zenoh nor any control
code; ``proxy`` and ``stress`` are the network side, over :class:`mascore.bus.Bus`.
"""
