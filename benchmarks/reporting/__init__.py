"""
The results page (``benchmarks/report.py``, the entry point) in modules of one job each.

- :mod:`reporting.settings`: the folders, the bootstrap settings, the paper's Table 1 / Table 2 numbers and how this
  repository's variants map onto them, the result sets the benchmarks are expected to produce
- :mod:`reporting.readers`: reading the result files (JSONs, run CSVs) into result sets and evaluation curves
- :mod:`reporting.stats`: per-seed statistics of a curve, and IQM with bootstrap intervals (``rliable``)
- :mod:`reporting.formatting`: numbers, cells, markdown tables, display names and links
- :mod:`reporting.table1`: section 1, the paper's Table 1 form (learning.py's runs)
- :mod:`reporting.table2`: section 2, the paper's Table 2 form (acceleration.py / learned_models.py)
- :mod:`reporting.plots`: section 3, the learning-curve figures (matplotlib)
- :mod:`reporting.differences`: section 4, the differences from the paper (``DIFFERENCES``, maintained by hand)
- :mod:`reporting.replication`: sections 5 and 6, how to replicate and the result sets found and missing
- :mod:`reporting.page`: the page from its sections
"""
