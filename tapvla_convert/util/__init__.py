"""Small helpers every layer may use: YAML reading, shipped files, thread budgets, image sizes."""
