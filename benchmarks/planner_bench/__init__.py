"""The planner benchmark's pieces (``benchmarks/bench_planner.py`` is its command line):
``tasks`` (the cached task set), ``peers`` (OMPL in Reeds-Shepp x R^6), ``runner`` (every
planner on the same tasks, one judge, independent feasibility), ``report`` (figures, Markdown)."""
