"""Transcriptions of an :class:`infoctl.OCP`: iLQR (:mod:`.ilqr`, with the augmented Lagrangian of
:mod:`.augmented_lagrangian` for state bounds) and direct multiple shooting (:mod:`.shooting`,
IPOPT), sharing the LQR kernel of :mod:`.lqr` (box-QP and backward pass)."""
