"""Observations: the runway renderer, TinyTaxiNet's preprocessing and the dataset readers/writers."""
