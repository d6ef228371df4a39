//! Synthetic robots with known parameters: the ground truth the estimators are checked against.
