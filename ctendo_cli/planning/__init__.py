"""ctendo planning."""
