"""The default configs (TOML), installed with bcp-jax as the package `bcp_jax.configs`:
`importlib.resources.files("bcp_jax.configs") / "default.toml"` finds them outside a checkout."""
