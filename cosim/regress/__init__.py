"""Nightly co-simulation regression: suites of campaigns, baselines, comparisons, fan-out on Dask.

==============  ===========================================================================
module          what it does
==============  ===========================================================================
``suite``       read and validate a suite file (``[[case]]`` tables, tolerances, expectations)
``case``        run one case: the campaign and, where asked, its gain verification
``baseline``    the on-disk case folder (CSV + JSON + sidecar), read, written, updated
``fingerprint`` the plant fingerprint: identified Markov parameters (or a dense H's norms), compared tightly
``compare``     tube and tolerance comparisons of a case against its baseline, expectations
``engine``      run many cases serially or on a Dask cluster (local or remote), in order; cluster loss;
                an external cluster on this machine (``ExternalCluster``, for tests and benchmarks)
``shipping``    the files a case reads, sent to workers by content, verified and cached there
``skew``        what a worker ran (code, FMU, scenario identity) against what the client expects
``run``         a whole regression run: select, run, compare, write records and history
``sweep``       grids and Monte Carlo over scenario keys on the same engine
``bench``       suite wall time serially vs on workers, per-case engine overhead
==============  ===========================================================================

Records are plain JSON-able data; rendering (JUnit XML, HTML, figures) lives in ``reports``.
"""
