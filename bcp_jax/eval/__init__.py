"""Evaluating execution strategies on a frozen base policy (`eval.py`, `bcp-eval`).

    config.py            EvalConfig: every key of an evaluation, validated before anything compiles
    registry.py          STRATEGIES: one entry per strategy (name, inputs, horizons, rule); add one here
    strategies.py        the baselines' horizon rules, pure JAX
    strategy_rollout.py  a batch of episodes under one strategy (the one chunk executor)
    runtime.py           inference time and the estimated runtime per episode
    loading.py           the trained head (shipped or a run directory), its base, the strategies
    compare.py           strategies side by side on the same instances: result rows
    sweep.py             phase sweep of one fixed horizon
    render.py            episode videos of the first instances
    report.py            paired tests, tables, plots and the output files
    outcomes.py          per-instance outcomes of one head (a shipped head against its run)
    run.py               one evaluation from a config: `evaluate(command, cfg)`

The command line is `bcp_jax.cli.evaluate`.
"""
