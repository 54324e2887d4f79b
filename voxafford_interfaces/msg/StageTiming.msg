# Wall-clock time one stage of a request took, e.g. "perception", "inference", "planning".
string stage
float32 ms
