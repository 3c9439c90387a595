"""Research tooling, apart from the runtime: benchmarks, the paper's reproduction, Storm.

* :mod:`.common` - the paper's numbers, the params-file finder, one timer, one row type, the
  two-norm distance, cold/warm timing in a fresh process;
* :mod:`.bench`, :mod:`.bench_lp`, :mod:`.bench_maps` - the ``reach-ros bench`` suites;
* :mod:`.node_latency`, :mod:`.node_burst` - the node benches (``--suite node``);
* :mod:`.reproduce`, :mod:`.storm` - ``reach-ros reproduce``.
"""
