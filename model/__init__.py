"""Social Attention for pedestrian trajectory prediction: network, data, training, evaluation."""

__version__ = "0.1.0"
