"""The benchmarks of ase-granular: ``python -m benchmarks`` (see ``study.py``).

Every study is a :class:`~benchmarks.study.Study` in a module of this package,
run by ``python -m benchmarks <study>``; ``python -m benchmarks --smoke``
runs them all at tiny sizes (CI).  ``compare.py`` is a tool of its own:
``python -m benchmarks.compare --old <tree> --new <tree>`` times two source
trees interleaved, each in its own processes.  Nothing is imported here, so
that BLAS threads can be pinned before numpy is.
"""
