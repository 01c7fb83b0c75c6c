"""The results page of a reproduction run: its records, tables, the paper's claims checked, its figures.

* :mod:`~torchrl_rnql.experiments.report.records` - the records folder a page is rendered from, and
  the run's provenance (``run.json``);
* :mod:`~torchrl_rnql.experiments.report.tables` - the markdown tables (the paper's Tables 2-5, navigation);
* :mod:`~torchrl_rnql.experiments.report.verdicts` - each of the paper's claims, confirmed or not;
* :mod:`~torchrl_rnql.experiments.report.sensitivity` - the L x N0 table of the two starts;
* :mod:`~torchrl_rnql.experiments.report.figures` - the figures (the paper's Figs. 5-17), and
  :mod:`~torchrl_rnql.experiments.report.curves` - the learning curves;
* :mod:`~torchrl_rnql.experiments.report.page` - the page itself.

Everything here reads records (plain data, see :mod:`torchrl_rnql.experiments.protocol`); only the
trajectory figures load modules and run environments.
"""
