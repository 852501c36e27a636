"""CLI command modules, one per command group; each imports heavy libraries lazily."""
