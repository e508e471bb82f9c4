"""``rigctl serve``: the rig as a long-running service with a command API
over Zenoh (``docs/service.md``).

- :mod:`rigctl.service.service` -- :class:`RigService`: the rig thread, the
  supervised hold at rest, jobs, the lease watchdog, shutdown.
- :mod:`rigctl.service.commands` -- one handler per API command.
- :mod:`rigctl.service.protocol` -- keys, bounded request parsing, replies.
- :mod:`rigctl.service.lease` -- one controller at a time.
- :mod:`rigctl.service.access` -- who may take the lease.
- :mod:`rigctl.service.runner` -- the :class:`Runner` interface and the
  in-process runner on :func:`rigctl.runtime.play.play_drive`.
- :mod:`rigctl.service.jobs`, :mod:`rigctl.service.store`,
  :mod:`rigctl.service.zero` -- jobs, the service's files, the rest readings.

The client for lab scripts is :class:`rigctl.client.RigClient`.
"""
