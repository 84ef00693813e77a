"""ctendo kinematics."""
