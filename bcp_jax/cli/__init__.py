"""bcp-jax command lines: `bcp_jax.cli.train:main` is `python train.py` and the `bcp-train` script."""
