"""Process setup every job script runs first, before anything imports ray.

Each ``jobs/NAME.py`` starts by putting the repository root where Python put ``jobs/``
(``sys.path[0]``): ``jobs/ingest.py`` would otherwise shadow the ``ingest`` package, and the
root is also where ``ray job submit --working-dir .`` unpacks the code, installed or not.
Then it calls :func:`prepare_process`, before its other imports (a separate import block, so
import sorting keeps it first).
"""

from __future__ import annotations

import os

LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def prepare_process() -> None:
    """Environment for an embedded local Ray.

    Without ``RAY_ADDRESS`` a job starts its own Ray, which binds to 127.0.0.1 only when
    ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``; Ray reads that once, when it is first imported
    (docs/ecosystem.md #20). With a cluster address the cluster's own setting applies.
    """
    if "RAY_ADDRESS" not in os.environ:
        os.environ.setdefault(LOOPBACK_ENV, "0")
