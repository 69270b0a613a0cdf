"""Contract files: case TOML, CSV tables, camera JSON, meshes, video readers."""
