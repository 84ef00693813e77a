"""ctendo vision."""
