"""Figures and reports: they read results (safe maps, reachable sets, recall curves) and compute nothing."""
