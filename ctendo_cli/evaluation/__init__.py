"""ctendo evaluation."""
