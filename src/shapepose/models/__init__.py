"""Networks: the Stage I embedding network and the Stage II regression network."""
