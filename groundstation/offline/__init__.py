"""Offline tools: the closed-loop simulator, its run folder and its figures."""
