"""Evaluation: the paper protocol (R runs x E held-out episodes per skill), reports and plots."""
