"""ctendo phantom."""
