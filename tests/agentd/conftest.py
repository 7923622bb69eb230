"""Test-session set-up for agentd's tests.

Small matrices everywhere: OpenBLAS threads only add contention, and on a
loaded 2-core machine they make scipy's expm of a 2x2 matrix about ten times
slower.  The variable only takes effect before numpy is first imported, which
is why it is set here (pytest imports this file before any test module of
this directory; ``tests/agentd`` is also the first directory collected).
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
