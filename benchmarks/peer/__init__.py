"""The peer suite (issue 7): mitvol against VTK on one scene, sparse volumes. Entry: peer_compare.py."""
