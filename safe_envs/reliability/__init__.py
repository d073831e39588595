"""Reliability: adversarial soak runs of every env behind every filter (:mod:`.soak`), with
the hostile policies of :mod:`.adversaries`."""
