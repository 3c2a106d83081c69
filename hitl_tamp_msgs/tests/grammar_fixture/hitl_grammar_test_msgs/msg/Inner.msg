string<=4 label "in"
int32 value
