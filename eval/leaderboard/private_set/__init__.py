"""What the scorer keeps private: withheld test labels and the answer keys that carry them.

:mod:`.release` cuts a labelled dataset into public datasets without the test labels (the private test
set among them); :mod:`.answer_key` writes and reads the keys that carry those labels.
"""
