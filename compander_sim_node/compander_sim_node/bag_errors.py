"""The error type of the bag modules (``bag_tools``, ``bag_qos``, ``bag_yaml``), kept apart so that they all
raise the same class, also when ``bag_tools`` runs as ``python -m compander_sim_node.bag_tools``."""


class BagError(Exception):
    """A bag (or one of its files) cannot be used; the message is one line meant for the user."""
