"""Evaluation: the paper's metrics of a trained run (`tmnet eval`, `run.evaluate_run` under an `EvalConfig`), of
its stages, of the box representation and of other methods' meshes, and their building blocks."""
