"""trifocal HTTP service: validates payloads, queues jobs on Redis (rq), serves results.

Knows nothing of numba: jobs are enqueued by dotted path with JSON arguments, and the
worker (worker/) is the only place where the service and the solver core meet.
"""
