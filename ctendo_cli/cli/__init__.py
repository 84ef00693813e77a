"""ctendo cli."""
