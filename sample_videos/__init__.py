"""The sample clips of a checkout, each ``NAME.mp4`` with its ``NAME.json`` ground truth.

A package only so that ``importlib.resources`` finds them in an editable install; the wheel
leaves the clips out, and a bare install generates them into its data directory instead.
"""
