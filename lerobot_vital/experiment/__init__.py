"""The paper's experiment on the simulated benchmark: data, training, evaluation and reports."""
