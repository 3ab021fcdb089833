"""The paper's pipeline: ``locodata demo`` and ``locodata reproduce`` (collect → compose →
train → eval per setting, resumable) and the paper's published tables beside ours.
"""
