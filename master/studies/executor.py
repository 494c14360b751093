"""Where a study's runs execute: serially in this process, or as tasks on dask.distributed (rebcosim.master.studies)."""

from __future__ import annotations


class Executor:
    """Runs tasks serially in this process (workers = 0) or on dask.distributed."""

    def __init__(self, scheduler: str | None, workers: int, retries: int):
        self.client = self.cluster = None
        self.retries = retries
        if scheduler or workers > 0:
            from distributed import Client, LocalCluster

            if scheduler:
                self.client = Client(scheduler)
            else:  # processes with one thread each: two pythonfmu units never share a process concurrently
                self.cluster = LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
                )
                self.client = Client(self.cluster)

    def map(self, fn, args_list, on_done):
        """Call ``fn(*args)`` for each args; ``on_done(index, row_or_exception)`` as each finishes."""
        if self.client is None:
            for i, args in enumerate(args_list):
                try:
                    on_done(i, fn(*args))
                except Exception as exc:  # kept as a failed row; the study goes on
                    on_done(i, exc)
            return
        from distributed import as_completed

        futures = {}
        for i, args in enumerate(args_list):
            futures[self.client.submit(fn, *args, retries=self.retries, pure=False)] = i
        for future in as_completed(list(futures)):
            i = futures[future]
            try:
                on_done(i, future.result())
            except Exception as exc:  # the task failed after its retries (or its worker died)
                on_done(i, exc)

    def share(self, value):
        """Send ``value`` to every worker once (a future the tasks receive resolved); as is when serial."""
        if self.client is None:
            return value
        return self.client.scatter([value], broadcast=True)[0]  # a list: a dict would be scattered per key

    def close(self):
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
