"""Can the gains work? Lemma 2 and Theorem 2, the control-rate condition, sampled-loop stability."""
