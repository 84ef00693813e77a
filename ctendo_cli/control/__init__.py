"""ctendo control."""
