"""ctendo segmentation."""
