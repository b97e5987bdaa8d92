"""The GP observation model and what is inferred with it: the GP (:mod:`.gp`, sparse FITC in
:mod:`.sparse_gp`), the moments and mutual information under a Gaussian belief
(:mod:`.information`), the belief update (:mod:`.belief`) and the naive reference of the
formulas (:mod:`.reference`)."""
