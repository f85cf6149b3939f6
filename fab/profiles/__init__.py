"""Built-in printer profiles (TOML data files, shipped as package data)."""
