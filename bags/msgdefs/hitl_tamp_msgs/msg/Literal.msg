string<=64 predicate
string<=64[<=8] args
bool negated
