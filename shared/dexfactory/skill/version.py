"""The reference skill's version, kept apart so that services which never plan a grasp can check it."""

#: Changes whenever the reference trajectory ξ (``skill.reference_trajectory``) changes for the same inputs.
#: A residual is learned over one reference trajectory and does not carry over to another, so a policy record
#: keeps the version it was trained over. 2: the fingers point down the palm's slope, the thumb offset 4.5 cm.
REFERENCE_SKILL_VERSION = 2
