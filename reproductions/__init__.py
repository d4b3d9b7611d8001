"""The pinned reproduction specs of the paper's experiments (YAML data, no code)."""
