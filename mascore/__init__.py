"""mascore: the plumbing every package of the project shares.

It holds what is neither mathematics of design, nor delays, nor control: the
project's errors, file reading, the installed-environment check and the one
module that speaks Rerun's version-dependent API.  It imports none of
``design``, ``netem`` and ``agentd``; all three may import it.
"""
