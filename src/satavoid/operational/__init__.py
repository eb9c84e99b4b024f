"""The `operational` GEO conjunction profile (docs/operational.md): 1-3 threats per event
(`operational.n_threats`, one by default), seven days of CDMs every 8 h with a shrinking
covariance, cm/s manoeuvres with a 10 N chemical (or 0.165 N electric) thruster, classical
controllers and operational metrics.

Modules: `scenario` (events and their CDM sequences, on the project's physics core and
STM), `burns` (the min-norm burn that brings a CDM's Pc to a target), `controllers`
(no_action, rule_based, impulsive, optimal), `evaluate` (nonlinear outcome check, metrics,
JSON and Markdown tables, the `operational-eval` subcommand).
"""
