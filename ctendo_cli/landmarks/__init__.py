"""``ctendo landmarks``: nostril, ostium and target proposed from a segmented cavity."""
