"""The analysis half: tools that read finished runs (CSV tables) and write reports and figures.

Nothing in the training half (``recipes/*.py``) imports from here; these modules may import the
training half's builders (``random_baseline`` evaluates a random policy exactly as training does).
"""
