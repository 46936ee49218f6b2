"""The model's figures, drawn from computed results only (stable solid, unstable dashed)."""
