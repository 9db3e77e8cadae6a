"""The physics process: the multibody plant of the paper's Section II."""
