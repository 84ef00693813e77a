"""ctendo registration."""
