# Labels from θ*'s discounted return. Defaults: the report's perfectly rational teacher (0.5 on ties).
defaults:
  - synthetic_schema
  - _self_

_target_: bridge.rlhf.teachers.SyntheticTeacher
gamma: ${oc.select:rlhf.gamma,${oc.select:reward_only.gamma,0.9}}   # the run's γ: rlhf.gamma, or reward_only.gamma
beta: null                # Boltzmann rationality (null: hard labels)
myopic: 1.0               # weight myopic^(T−1−t) on step t (1: not myopic)
mistake: 0.0              # probability of flipping a strict preference
skip_threshold: null      # skip pairs where neither return exceeds this
equal_threshold: 0.0      # returns this close are labelled "same"
