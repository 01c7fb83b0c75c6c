"""The results page of a reproduction run: its tables, the paper's claims checked, its figures.

* :mod:`~torchrl_rnql.experiments.report.tables` - the markdown tables (the paper's Tables 2-5, navigation);
* :mod:`~torchrl_rnql.experiments.report.verdicts` - each of the paper's claims, confirmed or not;
* :mod:`~torchrl_rnql.experiments.report.figures` - the figures (the paper's Figs. 5-17);
* :mod:`~torchrl_rnql.experiments.report.page` - the page itself and the run's environment record.

Everything here reads trial records (plain data, see :mod:`torchrl_rnql.experiments.protocol`); only
the figures load modules and run environments.
"""
