"""ctendo: CT-guided autonomous navigation of a robotic flexible endoscope.

Stages are pure functions in the sub-packages; ``ctendo_cli.cli`` glues files to them.
"""

__version__ = "0.1.0"
