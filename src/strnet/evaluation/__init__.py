"""Evaluation: closed-loop benchmark runner, tasks, measures and report (docs/design.md, "Closed-loop benchmark").

Modules: `metrics` (pure metric functions and measures), `tasks` (task specs and seeded episodes),
`agents` (agent interface, expert and random agents), `policy_agent` (a strnet policy through the
section-6 deployment loop), `runner` (episode loop), `report` (tables and plots), `bench_command` (`strnet bench`, the closed-loop benchmark);
`localisation` (the topological-map localisation of `strnet eval`, `eval_command`, beside the offline
metrics of `strnet.training.offline_metrics`, which training's validation shares).
"""
