# A synthetic person: judges the two constructions as they look, with no access to the six features. A bridge
# that stands beats one that does not; among failures the one that got further wins; among bridges, fewer blocks.
defaults:
  - person_schema
  - _self_

_target_: bridge.rlhf.teachers.PersonLikeTeacher
beta: null                # Boltzmann rationality on the judgement score (null: hard labels)
mistake: 0.0              # probability of flipping a strict preference
skip_threshold: null      # skip pairs where neither score exceeds this (successes score 100 − blocks)
equal_threshold: 0.0      # scores this close are labelled "same"
