"""The paper's study beyond its tables: plan conditioning, the oracle floor, the claims and the figures.

Each analysis reads a trained run's checkpoint and a generated data set (its OSM map, its test drives) and
returns plain numbers; ``tridentnet experiment paper`` (cli/experiment.py) runs them and writes the report.
"""
