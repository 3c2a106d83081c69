# A ground literal of the TAMP domain, e.g. Attached(nut, peg) or AtGrasp(nut, g3).

# Predicate name as spelled in the PDDL domain, e.g. "Attached".
string<=64 predicate
# The arguments in the predicate's parameter order: object names, or ids of sampled values
# (poses, grasps, configurations) as the planner names them.
string<=64[<=8] args
# True for the negated literal (not (predicate args...)).
bool negated false
