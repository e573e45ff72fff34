"""Evaluation: the paper's Section 5 experiments, statistics, figures and report.

* :mod:`.experiments` — the 16 Table 4 experiments over labelled takes: RMS, Pearson r, DTW;
* :mod:`.solver` — the synthesis engine driven with one QP structure per take;
* :mod:`.inputs` — reading analysis files (labels, library, gamma);
* :mod:`.words` — the Table 6 word evaluation;
* :mod:`.crossval` — beyond the paper: leave-one-repetition-out and cross-speaker libraries;
* :mod:`.stats` — classic Levene, one-way ANOVA, Tukey HSD (Tables 5 and 7);
* :mod:`.parallel` — local processes or a Dask cluster, identical results;
* :mod:`.run` — the whole evaluation of several analysis files;
* :mod:`.report` — report.md, report.html, rms.csv, stats.csv, figures.

See ``docs/evaluation.md``.
"""
