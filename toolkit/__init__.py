"""The offline toolkit: reconstruction, labelling, extraction, synthesis, evaluation."""
