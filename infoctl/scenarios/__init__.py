"""Scenario kinds: the contract and registry (:mod:`.base`) and the bundled kinds, the arm
(:mod:`.arm`, Experiment 1) and the finger (:mod:`.finger`, Experiment 2, MuJoCo)."""
