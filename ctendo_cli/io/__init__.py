"""ctendo io."""
