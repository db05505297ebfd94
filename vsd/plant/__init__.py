"""A plant of vsd cells behind zenoh routers (issue 18): the router convenience, the daemon's
router-link monitor, and the listing of live daemons."""
