"""The engines behind ``hil run``: one setup path, three ways to run it.

* :func:`hil.runner.embedded.run_embedded` -- plant, controller and recorder on
  python-can's ``virtual`` bus, stepped in order on one simulated clock
  (deterministic, faster than real time) or paced at 1x;
* :func:`hil.runner.threads.run_threads` -- plant and controller as threads, each
  on its own monotonic clock (the real-time loops without SocketCAN);
* :func:`hil.runner.processes.run_processes` -- ``hil record``, ``hil plant`` and
  ``hil controller`` as separate processes on SocketCAN.

Every engine takes the same :class:`hil.runner.options.RunOptions`, builds the
run from :func:`hil.runner.setup.prepare` and refuses (one line,
:class:`hil.runner.options.OptionRefused`) an option it cannot honour instead of
dropping it. :func:`hil.runner.finalize.finalize_run` then writes metrics.json,
the figures and run.json (``hil.common.runfolder`` describes the folder).
"""
