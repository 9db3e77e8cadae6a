"""The Dask worker plugin of campaigns (imported only where Dask is used: the [campaign] extra)."""

from __future__ import annotations

from distributed.diagnostics.plugin import WorkerPlugin


class JitPlugin(WorkerPlugin):
    """Loads the one-process loop's kernels as each worker starts, and on a worker that joins later."""

    name = "tricopter-jit"

    def setup(self, worker) -> None:  # noqa: ARG002 (the plugin protocol)
        from sitl.campaign.engine import init_worker

        init_worker()
