"""Hyperparameter tuning of a loss or a baseline on one env (paper Sec. 4 "Hyperparameter
tuning", App. E.3): :mod:`.spaces` (the paper's grids and the tuning seeds), :mod:`.config`
(a tuning's settings), :mod:`.study` (the Optuna study in a run directory, run and resumed)
and :mod:`.results` (its trials and the HPT Perf / HPT Gen configurations)."""
