"""The reference skill's version, kept apart so that services which never plan a grasp can check it."""

#: Bumped whenever the reference trajectory ξ (``skill.reference_trajectory``) changes for the same inputs: a
#: residual is learned over one reference trajectory and does not carry over to another, so each policy record
#: keeps the version it was trained over and a policy of another version is refused.
REFERENCE_SKILL_VERSION = 4
