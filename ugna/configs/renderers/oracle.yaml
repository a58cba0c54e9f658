# The oracle has nothing to size: every preset renders the ground truth.
tiny: {}
quick: {}
