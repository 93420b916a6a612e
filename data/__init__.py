"""Datasets ([LeRobot] v3 layout), clip sampling, normalisation, augmentation and LIBERO collection."""
