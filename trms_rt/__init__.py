"""trms-rt: model-free feedback linearisation and iterative learning control for the TRMS."""

__version__ = "0.1.0"
