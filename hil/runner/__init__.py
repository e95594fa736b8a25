"""The engines behind ``hil run``: one setup path, one entry, four ways to run it.

:func:`hil.runner.run.run` chooses the engine for the options:

* :func:`hil.runner.embedded.run_embedded` -- plant, controller and recorder on
  python-can's ``virtual`` bus, stepped in order on one simulated clock
  (deterministic, faster than real time) or paced at 1x;
* :func:`hil.runner.threads.run_threads` -- plant and controller as threads, each
  on its own monotonic clock (the real-time node loops without a bus between
  processes);
* :func:`hil.runner.processes.run_processes` -- ``hil record``, ``hil plant`` and
  ``hil controller`` as separate processes (SocketCAN, or udp_multicast inside
  a private network namespace), each handed its config file
  (:mod:`hil.runner.nodeconfig`) and run by one process shell
  (:mod:`hil.runner.nodeprocess`);
* :func:`hil.runner.chain.run_chain` -- the chain with a car, embedded (as
  processes: the processes engine with a car).

Every engine takes the same :class:`hil.runner.options.RunOptions`, builds the
run from :func:`hil.runner.setup.prepare` and its nodes from
:mod:`hil.runner.nodes` (parameters, faults and the car wired once), and refuses
(one line, :class:`hil.runner.options.OptionRefused`) an option it cannot honour
instead of dropping it. :func:`hil.runner.finalize.finalize_run` then writes
metrics.json, the figures and run.json (``hil.common.runfolder`` describes the
folder). Every real-time node runs the one deadline loop of
:mod:`hil.common.nodeloop`.
"""
